"""EPIO vs DeFiNe at equal latent count and width: training step time, activation memory, per-query decode
time, and how far each model is from invariant (the world-frame error).

Both models are built from presets (``--epio``/``--define``) in one process and measured interleaved;
the script prints absolute figures and the EPIO/DeFiNe ratios. ``--variant NAME=PRESET`` adds a row measured
the same way (e.g. another attention at the same width), with its ratios against EPIO.

    python benchmarks/bench_model.py                       # small CPU presets, 128x192 stereo pairs
    python benchmarks/bench_model.py --variant s2grid=epio_small_s2grid   # + the spherical-grid attention
    python benchmarks/bench_model.py --epio epio_paper --define define_paper --size 128x192
    python benchmarks/bench_model.py --device cuda --bf16  # on a GPU
    python benchmarks/bench_model.py --compile             # both training steps under torch.compile

Memory: on CUDA, peak allocated bytes of one training step; on CPU (no allocator statistics), the
bytes of the tensors autograd saves for backward (activation memory, which dominates the peak).

World-frame error: each model in float64 (the same seeded weights), ``max |f(g x) - f(x)| / max |f(x)|`` of
the predicted depths over ``--equivariance-trials`` random SE(3) changes ``g`` of every camera and query
(``equiperceiver.testing.world_frame_check``) on two seeded random views of ``--equivariance-size``; float
rounding for an exactly invariant model (~1e-15), of order 1 for DeFiNe.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from pathlib import Path

import torch

from equiperceiver.model import RAY_DEPTH, build_model, count_parameters
from equiperceiver.model.presets import load_model_config
from equiperceiver.testing import random_views_and_queries


def sync(device):
    if device.type == "cuda":
        torch.cuda.synchronize()


@contextlib.contextmanager
def saved_bytes_counter(counter: list):
    def pack(t):
        counter[0] += t.numel() * t.element_size()
        return t

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        yield


def train_step(model, views, queries, amp):
    with torch.autocast(device_type=views.images.device.type, dtype=torch.bfloat16, enabled=amp):
        out = model(views, queries)
    loss = out.prediction.float().log().abs().mean()
    loss.backward()


def encoder_step(model, views, amp):
    """Forward and backward of the encoder alone (a loss on the latents): the rest of a training step is
    the decoder's and the head's."""
    with torch.autocast(device_type=views.images.device.type, dtype=torch.bfloat16, enabled=amp):
        latents = model.encode(views).latents
    latents.float().square().mean().backward()


def fastest_step(model, step, *, repeats, device) -> float:
    """Seconds of the fastest of ``repeats`` training-mode calls of ``step()`` (after two warm-ups)."""
    model.train()
    times = []
    for i in range(repeats + 2):
        model.zero_grad(set_to_none=True)
        sync(device)
        t0 = time.perf_counter()
        step()
        sync(device)
        if i >= 2:
            times.append(time.perf_counter() - t0)
    return min(times)


def measure_encoder(model, views, *, repeats, amp, device):
    return fastest_step(model, lambda: encoder_step(model, views, amp), repeats=repeats, device=device)


def measure_train(model, views, queries, *, repeats, amp, device, eager=None):
    """Fastest training step of ``model`` and the activation memory of one step of ``eager`` (default
    ``model``: saved-tensor hooks are measured outside ``torch.compile``)."""
    fastest = fastest_step(
        model, lambda: train_step(model, views, queries, amp), repeats=repeats, device=device
    )
    model = model if eager is None else eager
    model.zero_grad(set_to_none=True)
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats()
        train_step(model, views, queries, amp)
        memory = torch.cuda.max_memory_allocated()
    else:
        counter = [0]
        with saved_bytes_counter(counter):
            train_step(model, views, queries, amp)
        memory = counter[0]
    return fastest, memory


def measure_decode(model, views, queries, *, repeats, amp, device):
    model.eval()
    with torch.no_grad(), torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=amp):
        encoded = model.encode(views)
        times = []
        for i in range(repeats + 1):
            sync(device)
            t0 = time.perf_counter()
            model.decode(encoded, queries)
            sync(device)
            if i >= 1:
                times.append(time.perf_counter() - t0)
    return min(times) / queries.num_queries


def world_frame_error(model, *, size: tuple[int, int], views: int, trials: int) -> float:
    """The float64 world-frame error of a copy of ``model`` (see the module docstring)."""
    import copy

    from equiperceiver.testing import world_frame_check

    gen = torch.Generator().manual_seed(1)
    v, q = random_views_and_queries(
        views=views, height=size[0], width=size[1], query_stride=4, dtype=torch.float64, generator=gen
    )
    check = copy.deepcopy(model).cpu().double()
    return world_frame_check(check, v, q, trials=trials, generator=gen)["max_rel_change"]


def compile_models(models: dict, views, queries, *, amp, device) -> dict:
    """``torch.compile`` each model; the first training step (the compilation) is timed and printed."""
    from e3nn import o3

    # e3nn's Irrep (a tuple) refuses len(); dynamo's guards on tuple attributes call it
    o3.Irrep.__len__ = tuple.__len__
    out = {}
    for name, model in models.items():
        out[name] = torch.compile(model, dynamic=False)
        out[name].train()
        sync(device)
        t0 = time.perf_counter()
        train_step(out[name], views, queries, amp)
        sync(device)
        print(f"  {name}: compiled in {time.perf_counter() - t0:.1f} s (the first training step)")
    return out


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--epio", default="epio_small")
    parser.add_argument("--define", default="define_small")
    parser.add_argument("--size", default="128x192")
    parser.add_argument("--batch", type=int, default=2)
    parser.add_argument("--views", type=int, default=2)
    parser.add_argument(
        "--train-queries", type=int, default=2048, help="query rays per sample in a training step"
    )
    parser.add_argument("--decode-queries", type=int, default=8192)
    parser.add_argument("--repeats", type=int, default=3, help="timed calls per round (the fastest counts)")
    parser.add_argument(
        "--rounds", type=int, default=2, help="interleaved rounds of both models (more resist machine noise)"
    )
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--bf16", action="store_true", help="autocast to bfloat16")
    parser.add_argument(
        "--compile",
        action="store_true",
        help="torch.compile both models (dynamic=False) and time their training steps; prints each model's "
        "compile time (the first step); the encoder and decode figures stay eager",
    )
    parser.add_argument(
        "--variant",
        action="append",
        default=[],
        metavar="NAME=PRESET",
        help="another model measured the same way (repeatable), its ratios against EPIO",
    )
    parser.add_argument(
        "--equivariance-trials",
        type=int,
        default=2,
        help="random world frames of the float64 world-frame error (0: skip it)",
    )
    parser.add_argument("--equivariance-size", default="64x64", help="HxW of its random views")
    parser.add_argument("overrides", nargs="*", help="key=value overrides applied to every model")
    parser.add_argument(
        "--json", metavar="PATH", help="also write the table here (the schema of benchmarks/report.py)"
    )
    args = parser.parse_args(argv)
    device = torch.device(args.device)
    h, w = (int(s) for s in args.size.split("x"))
    gen = torch.Generator().manual_seed(0)
    views, _ = random_views_and_queries(
        batch=args.batch, views=args.views, height=h, width=w, query_stride=8, generator=gen
    )
    views = views.to(device=device)
    from equiperceiver.containers import RayQueries

    def random_queries(n):
        idx = torch.randint(0, views.num_views, (args.batch, n), generator=gen)  # noqa: F841
        from equiperceiver.model import queries_for_cameras

        q, _ = queries_for_cameras(views.intrinsics.cpu(), views.cam_from_world.cpu(), h, w, stride=1)
        pick = torch.randint(0, q.num_queries, (n,), generator=gen)
        return RayQueries(q.origins[:, pick].to(device), q.directions[:, pick].to(device))

    train_q, decode_q = random_queries(args.train_queries), random_queries(args.decode_queries)
    variants = []
    for text in args.variant:
        name, sep, spec = text.partition("=")
        if not sep or not name or not spec or name in ("EPIO", "DeFiNe"):
            parser.error(f"--variant: expected NAME=PRESET with a new NAME, got {text!r}")
        variants.append((name, spec))
    models = {}
    for name, spec in (("EPIO", args.epio), ("DeFiNe", args.define), *variants):
        torch.manual_seed(0)
        models[name] = build_model(load_model_config(spec, args.overrides), RAY_DEPTH).to(device)
    timed = compile_models(models, views, train_q, amp=args.bf16, device=device) if args.compile else models
    results = {name: {"train": [], "encoder": [], "decode": []} for name in models}
    for _ in range(args.rounds):  # interleave so machine noise hits both alike
        for name, model in models.items():
            t, mem = measure_train(
                timed[name], views, train_q, repeats=args.repeats, amp=args.bf16, device=device, eager=model
            )
            results[name]["train"].append(t)
            results[name]["memory"] = mem
            results[name]["encoder"].append(
                measure_encoder(model, views, repeats=args.repeats, amp=args.bf16, device=device)
            )
            results[name]["decode"].append(
                measure_decode(model, views, decode_q, repeats=args.repeats, amp=args.bf16, device=device)
            )
    if args.equivariance_trials > 0:
        eq_size = tuple(int(s) for s in args.equivariance_size.split("x"))
        for name, model in models.items():
            results[name]["world_frame"] = world_frame_error(
                model, size=eq_size, views=args.views, trials=args.equivariance_trials
            )
    mem_label = "peak CUDA memory" if device.type == "cuda" else "activation memory (saved for backward)"
    print(
        f"{args.batch} x {args.views} views {h}x{w}, {args.train_queries} train queries/sample, "
        f"{args.decode_queries} decode queries, device {device}{' bf16' if args.bf16 else ''}"
        f"{', training steps compiled' if args.compile else ''}, "
        f"{torch.get_num_threads()} threads"
    )
    if args.equivariance_trials > 0:
        print(
            f"world-frame error: float64, {args.equivariance_trials} random SE(3) frames, {args.views} views "
            f"{args.equivariance_size}"
        )
    width = max(7, *(len(name) for name in models))
    for name, model in models.items():
        r = results[name]
        encoder, rest = min(r["encoder"]), min(r["train"]) - min(r["encoder"])
        error = f" | world-frame error {r['world_frame']:.1e}" if "world_frame" in r else ""
        print(
            f"  {name:<{width}} {count_parameters(model):>12,} params "
            f"| train step {min(r['train']) * 1e3:9.1f} ms "
            f"(encoder {encoder * 1e3:.1f}, rest {rest * 1e3:.1f}) "
            f"| {mem_label} {r['memory'] / 2**20:8.1f} MiB | decode {min(r['decode']) * 1e6:7.2f} us/query"
            f"{error}"
        )
    e, d = results["EPIO"], results["DeFiNe"]
    print(
        f"ratios EPIO/DeFiNe: training {min(e['train']) / min(d['train']):.2f}x (encoder "
        f"{min(e['encoder']) / min(d['encoder']):.2f}x), memory "
        f"{e['memory'] / d['memory']:.2f}x, per-query decode {min(e['decode']) / min(d['decode']):.2f}x"
    )
    for name, _ in variants:
        r = results[name]
        print(
            f"ratios {name}/EPIO: training {min(r['train']) / min(e['train']):.2f}x (encoder "
            f"{min(r['encoder']) / min(e['encoder']):.2f}x), memory {r['memory'] / e['memory']:.2f}x, "
            f"per-query decode {min(r['decode']) / min(e['decode']):.2f}x"
        )
    if args.json:
        write_json(args, models, results, {"EPIO": args.epio, "DeFiNe": args.define, **dict(variants)}, h, w)


def write_json(args, models: dict, results: dict, presets: dict, h: int, w: int) -> None:
    """The printed table as a results file of benchmarks/report.py (beside this script)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from report import write_results

    d = results["DeFiNe"]
    columns = ["model", "preset", "parameters", "train step (ms)", "step / DeFiNe's", "memory / DeFiNe's"]
    if args.equivariance_trials > 0:
        columns.append("world-frame error (float64)")
    memory = "peak CUDA" if args.device != "cpu" else "activation"
    rows = []
    for name, model in models.items():
        r = results[name]
        rows.append(
            {
                "model": name,
                "preset": presets[name],
                "parameters": f"{count_parameters(model):,}",
                "train step (ms)": round(min(r["train"]) * 1e3, 1),
                "step / DeFiNe's": f"{min(r['train']) / min(d['train']):.2f}x",
                "memory / DeFiNe's": f"{r['memory'] / d['memory']:.2f}x",
                "world-frame error (float64)": f"{r['world_frame']:.1e}" if "world_frame" in r else None,
            }
        )
    write_results(
        args.json,
        title=f"Training step (forward and backward) and {memory} memory, batch {args.batch} of "
        f"{args.views} views at {h}x{w}, {args.train_queries} query rays per sample, "
        f"device {args.device}{' bf16' if args.bf16 else ''}",
        script=__file__,
        columns=columns,
        rows=rows,
        threads=torch.get_num_threads(),
    )


if __name__ == "__main__":
    main()
