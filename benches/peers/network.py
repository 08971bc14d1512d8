"""PyTorch peer of the SPAGHETTI network, for `spaghetti bench network`.

Same architecture and sizes as the Rust model (read from the resolved training config that the
benchmark writes as JSON): decomposition f_a (MLP or transformer), Gaussian projection with
mirror symmetry, mixing transformer f_b, occupancy decoder f_c (sine encoding, pre-LayerNorm
cross-attention blocks, MLP head), and the training losses (occupancy BCE with similarity
augmentation, GMM likelihood, the disentanglement pass, latent regulariser) with two Adams.

Prints one JSON line: decoder inference queries/s and seconds per training step.
"""

import argparse
import json
import math
import time

import torch
import torch.nn as nn
import torch.nn.functional as F


def set_transformer(d, heads, layers):
    layer = nn.TransformerEncoderLayer(
        d, heads, dim_feedforward=2 * d, dropout=0.0, activation="relu",
        batch_first=True, norm_first=True)
    return nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)


class Decomposition(nn.Module):
    def __init__(self, c):
        super().__init__()
        self.m, self.h = c["parts"], c["dim_h"]
        self.expand = nn.Linear(c["dim_z"], self.m * self.h)
        kind = c["decomposition"]
        if "Mlp" in kind:
            hidden = kind["Mlp"]["hidden"]
            self.body = nn.Sequential(nn.Linear(self.h, hidden), nn.ReLU(), nn.Linear(hidden, self.h))
        else:
            t = kind["Transformer"]
            self.body = set_transformer(self.h, t["heads"], t["layers"])
        self.to_surface = nn.Linear(self.h, self.h)
        self.to_gaussian = nn.Linear(self.h, 16)

    def forward(self, z):
        x = self.body(self.expand(z).view(z.shape[0], self.m, self.h))
        return self.to_surface(x), self.to_gaussian(x)


def normalize(v):
    return v / v.norm(dim=-1, keepdim=True).clamp_min(1e-8)


def gaussians_from_raw(raw, symmetric):
    if symmetric:
        raw = raw[:, : raw.shape[1] // 2]
    u1, u2, u3 = raw[..., 0:3], raw[..., 3:6], raw[..., 6:9]
    p1 = normalize(u1)
    p2 = normalize(u2 - p1 * (p1 * u2).sum(-1, keepdim=True))
    p3 = normalize(u3 - p1 * (p1 * u3).sum(-1, keepdim=True) - p2 * (p2 * u3).sum(-1, keepdim=True))
    axes = torch.stack([p1, p2, p3], 2)
    lam = raw[..., 9:12] ** 2 + 1e-4
    mu = raw[..., 12:15]
    phi = raw[..., 15]
    if symmetric:
        flip = torch.tensor([-1.0, 1.0, 1.0])
        mu = torch.cat([mu, mu * flip], 1)
        axes = torch.cat([axes, axes * flip], 1)
        lam = torch.cat([lam, lam], 1)
        phi = torch.cat([phi, phi], 1)
    return mu, axes, lam, phi


def log_weighted_density(g, x):
    mu, axes, lam, phi = g
    d = x[:, None] - mu[:, :, None]
    local = d @ axes.transpose(2, 3)
    maha = (local ** 2 / lam[:, :, None]).sum(-1)
    log_norm = -0.5 * (lam.log().sum(-1) + 3 * math.log(2 * math.pi))
    return -0.5 * maha + log_norm[..., None] + F.log_softmax(phi, 1)[..., None]


class CrossBlock(nn.Module):
    def __init__(self, d, dkv, heads, ffn):
        super().__init__()
        self.heads = heads
        self.norm_attn = nn.LayerNorm(d)
        self.q = nn.Linear(d, d, bias=False)
        self.k = nn.Linear(dkv, d, bias=False)
        self.v = nn.Linear(dkv, d, bias=False)
        self.out = nn.Linear(d, d)
        self.norm_ffn = nn.LayerNorm(d)
        self.ffn = nn.Sequential(nn.Linear(d, ffn * d), nn.ReLU(), nn.Linear(ffn * d, d))

    def split(self, x):
        b, n, d = x.shape
        return x.view(b, n, self.heads, d // self.heads).transpose(1, 2)

    def keys_values(self, parts):
        return self.split(self.k(parts)), self.split(self.v(parts))

    def forward(self, x, kv, bias):
        b, n, d = x.shape
        k, v = kv
        q = self.split(self.q(self.norm_attn(x)))
        scores = q @ k.transpose(2, 3) / math.sqrt(q.shape[-1])
        if bias is not None:
            scores = scores + bias
        a = (scores.softmax(-1) @ v).transpose(1, 2).reshape(b, n, d)
        x = x + self.out(a)
        return x + self.ffn(self.norm_ffn(x))


class Decoder(nn.Module):
    def __init__(self, c):
        super().__init__()
        d = c["d_pe"]
        self.freq = c["pe_frequency"]
        self.encoding = nn.Linear(3, d - 3)
        nn.init.uniform_(self.encoding.weight, -1 / 3, 1 / 3)
        self.blocks = nn.ModuleList(
            CrossBlock(d, c["dim_h"], c["occupancy_heads"], c["ffn_ratio"])
            for _ in range(c["occupancy_layers"]))
        self.skip = c["head_skip"]
        width, layers = 2 * d, []
        for i, h in enumerate(c["head_hidden"]):
            layers.append(nn.Linear(width + (2 * d if self.skip == i else 0), h))
            width = h
        layers.append(nn.Linear(width, 1))
        self.head = nn.ModuleList(layers)

    def keys_values(self, parts):
        return [b.keys_values(parts) for b in self.blocks]

    def forward(self, x, kv, bias=None):
        pe = torch.cat([x, torch.sin(self.freq * self.encoding(x))], -1)
        h = pe
        for block, kvs in zip(self.blocks, kv):
            h = block(h, kvs, bias)
        inp = torch.cat([pe, h], -1)
        h = inp
        for i, layer in enumerate(self.head):
            if self.skip == i:
                h = torch.cat([h, inp], -1)
            h = layer(h)
            if i < len(self.head) - 1:
                h = F.relu(h)
        return h[..., 0]


class Spaghetti(nn.Module):
    def __init__(self, c):
        super().__init__()
        self.c = c
        self.decomposition = Decomposition(c)
        self.gaussian_embedding = nn.Linear(16, c["dim_h"])
        cf = c["center_frequencies"]
        self.center_embedding = nn.Linear(6 * cf, c["dim_h"]) if cf > 0 else None
        self.mixing = set_transformer(c["dim_h"], c["mixing_heads"], c["mixing_layers"]) if c["mixing"] else None
        self.decoder = Decoder(c)

    def decompose(self, z):
        codes, raw = self.decomposition(z)
        return codes, gaussians_from_raw(raw, self.c["symmetric"])

    def mix(self, codes, g, keep=None):
        mu, axes, lam, phi = (t.detach() for t in g)
        b, m = phi.shape
        flat = torch.cat([mu, axes.reshape(b, m, 9), phi[..., None], lam], -1)
        x = codes + self.gaussian_embedding(flat)
        if self.center_embedding is not None:
            feats = []
            for k in range(self.c["center_frequencies"]):
                s = mu * (math.pi * 2 ** k)
                feats += [s.sin(), s.cos()]
            x = x + self.center_embedding(torch.cat(feats, -1))
        if self.mixing is not None:
            x = self.mixing(x, src_key_padding_mask=None if keep is None else keep < 0.5)
        return x


def transformed(g, scale, shift):
    mu, axes, lam, phi = g
    return mu * scale[:, None, None] + shift[:, None], axes, lam * scale[:, None, None] ** 2, phi


def bce(logits, labels):
    return F.binary_cross_entropy_with_logits(logits, labels)


def train_step(model, latents, opt_net, opt_lat, batch, loss_c):
    interior, points, labels = batch
    b = points.shape[0]
    z = latents
    codes, g = model.decompose(z)
    gmm = -torch.logsumexp(log_weighted_density(g, interior), 1).mean() * loss_c["gmm_weight"]
    scale = 1 + (torch.rand(b) * 2 - 1) * loss_c["augment_scale"]
    shift = (torch.rand(b, 3) * 2 - 1) * loss_c["augment_translate"]
    moved = transformed(g, scale, shift)
    pts = points * scale[:, None, None] + shift[:, None]
    kv = model.decoder.keys_values(model.mix(codes, moved))
    occupancy = bce(model.decoder(pts, kv), labels)
    total = occupancy + gmm + z.norm(dim=1).mean() * loss_c["latent_weight"]
    if loss_c["disentangle"]:
        m = moved[3].shape[1]
        keep = (torch.rand(b, m) < 0.5).float()
        n = max(1, round(pts.shape[1] * loss_c["dis_fraction"]))
        p, lab = pts[:, :n], labels[:, :n]
        owner = log_weighted_density(tuple(t.detach() for t in moved), p.detach()).argmax(1)
        lab = lab * keep.gather(1, owner)
        bias = ((keep - 1) * 1e9)[:, None, None]
        kv = model.decoder.keys_values(model.mix(codes, moved, keep))
        total = total + bce(model.decoder(p, kv, bias), lab)
    reach = loss_c.get("move_shift") or 0.0
    if reach > 0:
        # Part moves: some parts shifted, the last points carried by the parts that own them.
        mu, axes, lam, phi = moved
        moving = (torch.rand(b, mu.shape[1]) < 0.5).float()
        n = max(1, round(pts.shape[1] * (loss_c.get("move_fraction") or 0.5)))
        p, lab = pts[:, -n:], labels[:, -n:]
        owner = log_weighted_density(tuple(t.detach() for t in moved), p.detach()).argmax(1)
        step = (torch.rand(b, 1, 3) * 2 - 1) * reach
        stretch = loss_c.get("move_stretch") or 0.0
        if stretch > 0:
            # The same work as the Rust pass: one axis scaled about a moving centre (the
            # covariance scaled along P's axes here, where Rust re-derives S Sigma S).
            log = math.log(1 + stretch)
            less_one = torch.zeros(b, 1, 3)
            less_one.scatter_(2, torch.randint(0, 3, (b, 1, 1)), torch.exp((torch.rand(b, 1, 1) * 2 - 1) * log) - 1)
            anchor = mu.detach()[:, :1]
            p = p + moving.gather(1, owner)[..., None] * ((p - anchor) * less_one + step)
            mu = mu + moving[..., None] * ((mu - anchor) * less_one + step)
            lam = lam * (1 + moving[..., None] * less_one) ** 2
        else:
            p = p + moving.gather(1, owner)[..., None] * step
            mu = mu + moving[..., None] * step
        kv = model.decoder.keys_values(model.mix(codes, (mu, axes, lam, phi)))
        total = total + bce(model.decoder(p, kv), lab)
    opt_net.zero_grad()
    opt_lat.zero_grad()
    total.backward()
    opt_net.step()
    opt_lat.step()
    return float(total)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("config")
    ap.add_argument("--queries", type=int, default=65536)
    ap.add_argument("--chunk", type=int, default=8192)
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--device", default="cpu", help="cpu, or cuda")
    a = ap.parse_args()
    cfg = json.load(open(a.config))
    c, loss_c = cfg["model"], cfg["loss"]
    # Every tensor, the random ones of a step included, on the device; CUDA runs
    # asynchronously, so the clocks stop only once it is done.
    torch.set_default_device(a.device)
    sync = torch.cuda.synchronize if a.device.startswith("cuda") else (lambda: None)
    torch.manual_seed(0)
    model = Spaghetti(c)

    with torch.inference_mode():
        codes, g = model.decompose(torch.randn(1, c["dim_z"]) / math.sqrt(c["dim_z"]))
        kv = model.decoder.keys_values(model.mix(codes, g))
        x = torch.rand(1, a.queries, 3) * 2 - 1
        model.decoder(x[:, : a.chunk], kv)
        sync()
        t = time.perf_counter()
        for s in range(0, a.queries, a.chunk):
            model.decoder(x[:, s : s + a.chunk], kv)
        sync()
        inference = a.queries / (time.perf_counter() - t)

    b, no, ni = cfg["batch_shapes"], cfg["occupancy_points"], cfg["interior_points"]
    latents = nn.Parameter(torch.randn(b, c["dim_z"]) / math.sqrt(c["dim_z"]))
    opt_net = torch.optim.Adam(model.parameters(), lr=cfg["lr"])
    opt_lat = torch.optim.Adam([latents], lr=cfg["latent_lr"])
    batch = (torch.rand(b, ni, 3) * 1.2 - 0.6, torch.rand(b, no, 3) * 2 - 1,
             (torch.rand(b, no) < 0.3).float())
    train_step(model, latents, opt_net, opt_lat, batch, loss_c)
    sync()
    t = time.perf_counter()
    for _ in range(a.steps):
        train_step(model, latents, opt_net, opt_lat, batch, loss_c)
    sync()
    step = (time.perf_counter() - t) / a.steps
    print(json.dumps({
        "torch": torch.__version__, "threads": torch.get_num_threads(),
        "parameters": sum(p.numel() for p in model.parameters()),
        "inference_queries_per_s": inference, "train_step_s": step,
    }))


if __name__ == "__main__":
    main()
