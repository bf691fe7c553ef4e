"""Cost against batch size and map size, from the figures the other benches wrote.

Reads (nothing is timed here; each panel is labelled with the date of the run it plots):
``bench/eikonal_results.json`` (bench_eikonal.py), ``bench/figures/bench_mapping.json``
(bench_mapping.py), ``bench/figures/bench_eval.json`` (bench_eval.py) and
``bench/figures/bench_sim.json`` (bench_sim.py). Writes ``bench/figures/scaling.png``.

    python bench/scaling_plots.py [--out bench/figures/scaling.png]
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _load(path: Path) -> dict:
    if not path.is_file():
        raise SystemExit(f"{path} is missing: run the bench that writes it first")
    return json.loads(path.read_text())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--out", default=str(HERE / "figures" / "scaling.png"))
    args = ap.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    eik = _load(HERE / "eikonal_results.json")
    fus = _load(HERE / "figures" / "bench_mapping.json")
    ev = _load(HERE / "figures" / "bench_eval.json")
    sim = _load(HERE / "figures" / "bench_sim.json")
    fig, ax = plt.subplots(2, 2, figsize=(10, 8))

    a = ax[0, 0]  # eikonal: per-map time against the map side
    sides = [r["size"] for r in eik["scaling"]]
    a.loglog(sides, [1e3 * r["one"] for r in eik["scaling"]], "o-", label="ours, one map")
    a.loglog(
        sides, [1e3 * r["per_map_b8"] for r in eik["scaling"]], "o-", label="ours, B=8 per map"
    )
    a.loglog(sides, [1e3 * r["skfmm_o1"] for r in eik["scaling"]], "s--", label="scikit-fmm o1")
    a.set_xlabel("map side (cells)")
    a.set_ylabel("ms per map")
    a.set_title("eikonal distance field (bench_eikonal.py)", fontsize=9)
    a.legend(fontsize=8)

    a = ax[0, 1]  # fusion: per-frame time against the batch
    for image in ("256x256", "160x120"):
        rows = [c for c in fus["cases"] if c["image"] == image]
        bs = [c["B"] for c in rows]
        for who, style in (("ours", "o-"), ("numpy", "s--"), ("torch", "^:")):
            ys = [c["per_frame_ms"][who] for c in rows]
            a.semilogy(bs, ys, style, label=f"{who} {image}")
    a.set_xscale("log", base=2)
    a.set_xlabel("batch B (frames per call)")
    a.set_ylabel("ms per frame (median wall)")
    a.set_title(f"map fusion (bench_mapping.py, {fus['meta']['date_utc']} UTC)", fontsize=9)
    a.legend(fontsize=7, ncol=2)

    a = ax[1, 0]  # evaluation: episodes per minute against the batch
    ours = [r for r in ev["rows"] if r["pipeline"].startswith("ours B=")]
    bs = [int(re.search(r"B=(\d+)", r["pipeline"]).group(1)) for r in ours]
    a.plot(bs, [r["episodes_per_min"] for r in ours], "o-", label="ours (batched runner)")
    refs = [r for r in ev["rows"] if r["pipeline"].startswith("reference")]
    for r, colour in zip(refs, ("black", "grey", "tab:red"), strict=False):
        a.axhline(r["episodes_per_min"], ls="--", lw=1, color=colour, label=r["pipeline"])
    a.set_xscale("log", base=2)
    a.set_xlabel("batch B (lanes)")
    a.set_ylabel("episodes / min")
    a.set_title(f"evaluation (bench_eval.py, {ev['date']})", fontsize=9)
    a.legend(fontsize=7)

    a = ax[1, 1]  # renderer: frames per second against the batch, per resolution
    rend = [r for r in sim["rows"] if r["kind"] == "render"]
    seen = set()
    for r in rend:
        key = (r["res"], r["boxes"])
        if key in seen:
            continue
        seen.add(key)
        rows = [q for q in rend if (q["res"], q["boxes"]) == key]
        rows = rows[: len({q["batch"] for q in rows})]  # the first block of this key
        a.plot(
            [q["batch"] for q in rows],
            [q["fps"] for q in rows],
            "o-",
            label=f"{key[0]} px, {key[1]} boxes",
        )
    a.set_xscale("log", base=2)
    a.set_xlabel("batch B (cameras per call)")
    a.set_ylabel("frames / s (wall)")
    a.set_title(f"ray caster, box houses (bench_sim.py, {sim['date']})", fontsize=9)
    a.legend(fontsize=7)

    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
