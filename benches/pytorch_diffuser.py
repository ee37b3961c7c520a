#!/usr/bin/env python3
"""PyTorch peer of the denoiser and planner benchmarks, and the U-Net's cross-framework fixture.

A from-scratch PyTorch implementation of Diffuser's temporal U-Net (Janner et al., 2022: residual
temporal blocks of Conv1d(k=5) -> GroupNorm(8) -> Mish, sinusoidal time embedding -> MLP,
Conv1d(3, stride 2, pad 1) downsamplers, ConvTranspose1d(4, stride 2, pad 1) upsamplers, the
unused first skip) with the state-dict names of the original, so the toolkit's safetensors
checkpoints load into it with `strict=True`. It times exactly what the Rust benchmarks time:

* `train`: one training step (forward, x0-prediction L2 loss, backward, Adam 2e-4, EMA) at
  horizon 32, batch 256, on the shipped network shape (dim 32, mults (1, 2, 4));
* `sample`: the full reverse DDPM chain (256 steps) at batch 8, horizon 32, with inpainting;
* `diffuser`: one Diffuser plan, H = 384, T = 256, batch 1, on the paper's (1, 4, 8) network and
  the shipped one;
* `bridges`: one G2SD bridge batch, M segments of N = 32, T = 256, for M in 1, 2, 4, 7.

Usage (PyTorch and safetensors in any virtual environment; nothing here runs in the test suite):

    python3 benches/pytorch_diffuser.py --threads 1 --runs 5
    python3 benches/pytorch_diffuser.py --fixture tests/data/unet-pytorch.safetensors

`--fixture` writes small seeded networks, an input, PyTorch's output and PyTorch's gradients
of a fixed scalar loss with respect to the input and every parameter; `tests/temporal_unet.rs`
checks the Rust network against them, so the test suite needs no PyTorch.
"""

import argparse
import math
import platform
import statistics
import time

import torch
from torch import nn


def cpu_name():
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


class Conv1dBlock(nn.Module):
    """Conv1d -> GroupNorm -> Mish. Indices 1 and 3 hold no parameters (the original's
    rearranges), so the state-dict names are `block.0.*` and `block.2.*` as in Diffuser."""

    def __init__(self, c_in, c_out, kernel, groups=8):
        super().__init__()
        self.block = nn.Sequential(
            nn.Conv1d(c_in, c_out, kernel, padding=kernel // 2),
            nn.Identity(),
            nn.GroupNorm(groups, c_out),
            nn.Identity(),
            nn.Mish(),
        )

    def forward(self, x):
        return self.block(x)


class ResidualTemporalBlock(nn.Module):
    def __init__(self, c_in, c_out, embed_dim, kernel=5, groups=8):
        super().__init__()
        self.blocks = nn.ModuleList(
            [Conv1dBlock(c_in, c_out, kernel, groups), Conv1dBlock(c_out, c_out, kernel, groups)]
        )
        self.time_mlp = nn.Sequential(nn.Mish(), nn.Linear(embed_dim, c_out))
        self.residual_conv = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x, t):
        out = self.blocks[0](x) + self.time_mlp(t)[:, :, None]
        out = self.blocks[1](out)
        return out + self.residual_conv(x)


class SinusoidalPosEmb(nn.Module):
    def __init__(self, dim):
        super().__init__()
        self.dim = dim

    def forward(self, t):
        half = self.dim // 2
        scale = math.log(10000) / (half - 1)
        freqs = torch.exp(torch.arange(half, dtype=torch.float32) * -scale)
        args = t.float()[:, None] * freqs[None, :]
        return torch.cat((args.sin(), args.cos()), dim=-1)


class Resample(nn.Module):
    def __init__(self, conv):
        super().__init__()
        self.conv = conv

    def forward(self, x):
        return self.conv(x)


class TemporalUnet(nn.Module):
    """Input and output `(batch, horizon, transition)`, time `(batch,)` step indices."""

    def __init__(self, transition, dim=32, dim_mults=(1, 2, 4), down_kernels=None, up_kernels=None):
        super().__init__()
        dims = [transition] + [dim * m for m in dim_mults]
        in_out = list(zip(dims[:-1], dims[1:]))
        levels = len(in_out)
        down_kernels = list(down_kernels or [3] * (levels - 1))
        up_kernels = list(up_kernels or [4] * (levels - 1))
        self.time_mlp = nn.Sequential(
            SinusoidalPosEmb(dim), nn.Linear(dim, 4 * dim), nn.Mish(), nn.Linear(4 * dim, dim)
        )
        self.downs = nn.ModuleList()
        for i, (c_in, c_out) in enumerate(in_out):
            last = i == levels - 1
            self.downs.append(
                nn.ModuleList(
                    [
                        ResidualTemporalBlock(c_in, c_out, dim),
                        ResidualTemporalBlock(c_out, c_out, dim),
                        nn.Identity()
                        if last
                        else Resample(nn.Conv1d(c_out, c_out, down_kernels[i], 2, 1)),
                    ]
                )
            )
        mid = dims[-1]
        self.mid_block1 = ResidualTemporalBlock(mid, mid, dim)
        self.mid_block2 = ResidualTemporalBlock(mid, mid, dim)
        self.ups = nn.ModuleList()
        for j, (c_in, c_out) in enumerate(reversed(in_out[1:])):
            self.ups.append(
                nn.ModuleList(
                    [
                        ResidualTemporalBlock(2 * c_out, c_in, dim),
                        ResidualTemporalBlock(c_in, c_in, dim),
                        Resample(nn.ConvTranspose1d(c_in, c_in, up_kernels[j], 2, 1)),
                    ]
                )
            )
        self.final_conv = nn.Sequential(Conv1dBlock(dim, dim, 5), nn.Conv1d(dim, transition, 1))

    def forward(self, x, t):
        x = x.transpose(1, 2)
        t = self.time_mlp(t)
        skips = []
        for rtb1, rtb2, down in self.downs:
            x = rtb2(rtb1(x, t), t)
            skips.append(x)
            x = down(x)
        x = self.mid_block2(self.mid_block1(x, t), t)
        for rtb1, rtb2, up in self.ups:
            x = torch.cat((x, skips.pop()), dim=1)
            x = up(rtb2(rtb1(x, t), t))
        return self.final_conv(x).transpose(1, 2)


def cosine_betas(n_steps, s=0.008):
    """Diffuser's cosine schedule in float64, betas clipped at 0.999."""
    steps = n_steps + 1
    xs = torch.linspace(0, steps, steps, dtype=torch.float64)
    ab = torch.cos(((xs / steps) + s) / (1 + s) * math.pi * 0.5) ** 2
    ab = ab / ab[0]
    return torch.clip(1 - ab[1:] / ab[:-1], 0, 0.999)


class Ddpm:
    """The reverse chain of the toolkit's sampler: x0-prediction clamped to [-1, 1], the
    posterior mean, noise of the clipped posterior log-variance for t > 0, inpainting of the
    conditioned entries after every step."""

    def __init__(self, n_steps):
        betas = cosine_betas(n_steps)
        alphas = 1 - betas
        ab = torch.cumprod(alphas, 0)
        abp = torch.cat((torch.ones(1, dtype=torch.float64), ab[:-1]))
        var = betas * (1 - abp) / (1 - ab)
        self.n_steps = n_steps
        self.sqrt_ab = ab.sqrt().float()
        self.sqrt_1mab = (1 - ab).sqrt().float()
        self.coef1 = (betas * abp.sqrt() / (1 - ab)).float()
        self.coef2 = ((1 - abp) * alphas.sqrt() / (1 - ab)).float()
        self.std = torch.exp(0.5 * torch.log(var.clamp(min=1e-20))).float()

    @torch.inference_mode()
    def sample(self, net, mask, values, generator):
        x = torch.randn(values.shape, generator=generator)
        x = torch.where(mask, values, x)
        batch = x.shape[0]
        for t in reversed(range(self.n_steps)):
            tt = torch.full((batch,), t, dtype=torch.long)
            x0 = net(x, tt).clamp(-1, 1)
            mean = self.coef1[t] * x0 + self.coef2[t] * x
            if t > 0:
                mean = mean + self.std[t] * torch.randn(x.shape, generator=generator)
            x = torch.where(mask, values, mean)
        return x


def endpoint_conditions(batch, horizon, transition, action_dim, generator):
    """Start and end states pinned (every observation entry of the first and last step)."""
    values = torch.rand((batch, horizon, transition), generator=generator) * 2 - 1
    mask = torch.zeros((batch, horizon, transition), dtype=torch.bool)
    mask[:, 0, action_dim:] = True
    mask[:, -1, action_dim:] = True
    return mask, values


def median_time(fn, runs):
    fn()  # warm-up
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def bench(args):
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(0)
    transition, action_dim = 6, 2
    print(f"machine: {cpu_name()}; torch {torch.__version__}; threads {torch.get_num_threads()}")
    shipped = TemporalUnet(transition, 32, (1, 2, 4))
    paper = TemporalUnet(transition, 32, (1, 4, 8))
    if args.weights:
        from safetensors.torch import load_file

        shipped.load_state_dict(load_file(args.weights), strict=True)
        print(f"shipped network: weights from {args.weights} (strict load)")
    count = lambda net: sum(p.numel() for p in net.parameters())
    print(f"networks: shipped (1, 2, 4) {count(shipped)} parameters, paper (1, 4, 8) {count(paper)}")
    ddpm = Ddpm(256)
    wanted = set(args.only.split(",")) if args.only else None
    want = lambda name: wanted is None or name in wanted

    if want("train"):
        net = TemporalUnet(transition, 32, (1, 2, 4))
        ema = TemporalUnet(transition, 32, (1, 2, 4))
        ema.load_state_dict(net.state_dict())
        opt = torch.optim.Adam(net.parameters(), lr=2e-4)
        x0 = torch.rand((256, 32, transition), generator=gen) * 2 - 1
        mask, _ = endpoint_conditions(256, 32, transition, action_dim, gen)

        def step():
            t = torch.randint(0, 256, (256,), generator=gen)
            noise = torch.randn(x0.shape, generator=gen)
            xt = ddpm.sqrt_ab[t][:, None, None] * x0 + ddpm.sqrt_1mab[t][:, None, None] * noise
            xt = torch.where(mask, x0, xt)
            loss = ((net(xt, t) - x0) ** 2).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            with torch.no_grad():
                for pe, p in zip(ema.parameters(), net.parameters()):
                    pe.mul_(0.995).add_(p, alpha=0.005)

        ms = median_time(step, args.runs) * 1e3
        print(f"train: batch 256, horizon 32, shipped network: median {ms:.1f} ms")

    def sample_time(net, batch, horizon, runs):
        mask, values = endpoint_conditions(batch, horizon, transition, action_dim, gen)
        return median_time(lambda: ddpm.sample(net, mask, values, gen), runs)

    if want("sample"):
        s = sample_time(shipped, 8, 32, max(1, (args.runs + 1) // 2))
        print(f"sample: 256 steps, batch 8, horizon 32, shipped network: median {s * 1e3:.1f} ms")
    if want("diffuser"):
        for label, net in (("paper (1, 4, 8)", paper), ("shipped (1, 2, 4)", shipped)):
            s = sample_time(net, 1, 384, args.runs)
            print(f"diffuser: H 384, T 256, batch 1, network {label}: median {s:.3f} s")
    if want("bridges"):
        for label, net in (("shipped (1, 2, 4)", shipped), ("paper (1, 4, 8)", paper)):
            for m in (1, 2, 4, 7):
                s = sample_time(net, m, 32, args.runs)
                print(f"bridges: M {m}, N 32, T 256, network {label}: median {s:.3f} s")


def fixture(path):
    """Two seeded small networks (Diffuser's resampling and HD's high-level kernels), an input,
    time steps, the output and the gradients of `sum(out * r)` for a fixed random `r`."""
    from safetensors.torch import save_file

    torch.manual_seed(7)
    tensors = {}
    nets = {
        "a": (TemporalUnet(6, 8, (1, 2, 4)), 16),
        "b": (TemporalUnet(6, 8, (1, 2, 4), down_kernels=(4, 3), up_kernels=(3, 4)), 26),
    }
    for prefix, (net, horizon) in nets.items():
        # Random, non-default affine GroupNorm parameters so that their gradients are tested.
        with torch.no_grad():
            for name, p in net.named_parameters():
                if ".block.2." in name:
                    p.copy_(torch.rand(p.shape) + 0.5 if name.endswith("weight") else torch.randn(p.shape) * 0.3)
        x = (torch.rand((3, horizon, 6)) * 2 - 1).requires_grad_(True)
        t = torch.tensor([0, 100, 255], dtype=torch.long)
        out = net(x, t)
        r = torch.randn(out.shape)
        (out * r).sum().backward()
        tensors[f"{prefix}.input"] = x.detach()
        tensors[f"{prefix}.time"] = t
        tensors[f"{prefix}.output"] = out.detach()
        tensors[f"{prefix}.cotangent"] = r
        tensors[f"{prefix}.grad_input"] = x.grad
        for name, p in net.named_parameters():
            tensors[f"{prefix}.param.{name}"] = p.detach().clone()
            tensors[f"{prefix}.grad.{name}"] = p.grad
    meta = {
        "format": "g2sd-unet-pytorch-fixture-v1",
        "torch": torch.__version__,
        "a": "transition 6, dim 8, mults (1, 2, 4), horizon 16, down (3, 3), up (4, 4)",
        "b": "transition 6, dim 8, mults (1, 2, 4), horizon 26, down (4, 3), up (3, 4)",
    }
    save_file({k: v.contiguous() for k, v in tensors.items()}, path, metadata=meta)
    print(f"wrote {len(tensors)} tensors to {path}")


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--weights", help="load the shipped network's weights (safetensors)")
    p.add_argument("--only", help="comma-separated subset of train,sample,diffuser,bridges")
    p.add_argument("--fixture", help="write the cross-framework fixture here and exit")
    args = p.parse_args()
    if args.fixture:
        fixture(args.fixture)
    else:
        bench(args)


if __name__ == "__main__":
    main()
