#!/usr/bin/env python3
"""The lens-domain trade on the real-glass references: exit-direction error and image PSNR
against whole-process time, for every refraction model and for `exact-lens` through 1, 2,
4, ... 256 lens domains, on `renders/spot_glass` (pixels whose reference path crosses two
surfaces) and `renders/vase_glass` (three to four: its two thin walls).

usage: scripts/domains_trade.py [--shared DIR] [--bin LENSFIT] [--size N] [--spp N]
                                [--runs N] [--out DIR]

Each configuration is rendered `--runs` times, interleaved with the others, and its time is
the median of those runs (the whole `lensfit render` process); the first run's image and
directions are scored with `bench/score_render.py`. Writes `DIR/domains_trade.md` (the
tables the README quotes), `DIR/domains_trade.json` and `DIR/domains_trade.png` (error
against time, log axes). Needs numpy, scipy, pillow and matplotlib.
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

SCENES = {"spot_glass": "2-2", "vase_glass": "3-4"}
MODELS = ["none", "single-interface", "paraxial-lens", "ray-traced"]
BUDGETS = [1, 2, 4, 8, 16, 32, 64, 128, 256]


def configurations():
    for m in MODELS:
        yield (m, None, m)
    for k in BUDGETS:
        d = None if k == 1 else {"tolerance": 1e-6, "max_domains": k}
        yield ("exact-lens", d, f"exact-lens, {k} domain{'s' if k > 1 else ''}")
    yield ("exact-lens", {}, "exact-lens, default budget")


def scene_file(shared, name, model, domains, size, spp, out):
    renders = os.path.join(shared, "renders")
    s = json.load(open(os.path.join(renders, f"{name}.json")))
    for k, v in s["environment"]["faces"].items():
        s["environment"]["faces"][k] = os.path.normpath(os.path.join(renders, v))
    mesh = s["objects"][0]["shape"]["mesh"]
    mesh["path"] = os.path.join(renders, mesh["path"])
    if domains is not None:
        mesh["domains"] = domains
    s["refraction"], s["fresnel"], s["spp"] = model, False, spp
    s["camera"]["width"] = s["camera"]["height"] = size
    json.dump(s, open(out, "w"))


def main():
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    ap = argparse.ArgumentParser()
    ap.add_argument("--shared", default=os.path.join(root, "..", "shared"))
    ap.add_argument("--bin", default=os.path.join(root, "target", "release", "lensfit"))
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--spp", type=int, default=4)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--out", default=os.path.join(root, "docs"))
    a = ap.parse_args()
    score = os.path.join(a.shared, "bench", "score_render.py")
    work = tempfile.mkdtemp(prefix="lensfit-trade-")
    rows, times = {}, {}
    for run in range(a.runs):
        for name in SCENES:
            for i, (model, domains, label) in enumerate(configurations()):
                tag = f"{name}-{i}"
                js = os.path.join(work, tag + ".json")
                scene_file(a.shared, name, model, domains, a.size, a.spp, js)
                png, npy = os.path.join(work, tag + ".png"), os.path.join(work, tag + ".npy")
                t0 = time.perf_counter()
                subprocess.run([a.bin, "render", js, "-o", png, "--directions", npy],
                               check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                times.setdefault((name, label), []).append(time.perf_counter() - t0)
                if run == 0 and a.size == 256:
                    out = subprocess.run([sys.executable, score, os.path.join(a.shared, "renders"),
                                          name, "refract_only", png, npy,
                                          "--paths", SCENES[name]],
                                         check=True, capture_output=True, text=True).stdout
                    rows[(name, label)] = json.loads(out)
    result = []
    for (name, label), t in times.items():
        r = rows.get((name, label), {})
        result.append({"scene": name, "config": label, "paths": SCENES[name],
                       "p50_deg": r.get("dir_p50_deg"), "p95_deg": r.get("dir_p95_deg"),
                       "psnr_db": r.get("psnr_db"), "seconds": statistics.median(t),
                       "seconds_spread": [min(t), max(t)]})
    os.makedirs(a.out, exist_ok=True)
    json.dump(result, open(os.path.join(a.out, "domains_trade.json"), "w"), indent=1)
    with open(os.path.join(a.out, "domains_trade.md"), "w") as f:
        for name in SCENES:
            f.write(f"\n`{name}` ({a.size}², {a.spp} spp, pixels of {SCENES[name]} surfaces)\n\n")
            f.write("| model | p50 (°) | p95 (°) | image (dB) | time (s) |\n|---|---:|---:|---:|---:|\n")
            for r in result:
                if r["scene"] == name:
                    fmt = lambda v, p: "" if v is None else f"{v:.{p}f}"
                    f.write(f"| {r['config']} | {fmt(r['p50_deg'], 2)} | {fmt(r['p95_deg'], 2)} | "
                            f"{fmt(r['psnr_db'], 1)} | {r['seconds']:.2f} |\n")
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib missing: no plot", file=sys.stderr)
        return
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    for ax, name in zip(axes, SCENES):
        pts = [r for r in result if r["scene"] == name and r["p95_deg"] is not None]
        for r in pts:
            domains = r["config"].startswith("exact-lens")
            ax.scatter(r["seconds"], max(r["p95_deg"], 1e-3), marker="o" if domains else "s",
                       color="tab:blue" if domains else "tab:orange")
            ax.annotate(r["config"].replace("exact-lens, ", ""), (r["seconds"], max(r["p95_deg"], 1e-3)),
                        fontsize=7, xytext=(3, 3), textcoords="offset points")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("whole render process (s)")
        ax.set_ylabel(f"p95 exit-direction error, {SCENES[name]} surfaces (°)")
        ax.set_title(f"{name}: exact-lens through K domains (o), other models (□)")
        ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(os.path.join(a.out, "domains_trade.png"), dpi=110)


if __name__ == "__main__":
    main()
