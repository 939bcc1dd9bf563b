#!/usr/bin/env python3
"""One line per `ct4d run` report (report.json, or a run folder holding one): the wall, the
restores' time, and the restored phases against the truth (NCC, RMSE, tumour centre of
mass and volume, field error), to compare settings on one acquisition.
  python3 bench/compare_runs.py RUN_OR_REPORT_JSON [...]"""
import json
import os
import sys


def load(path):
    f = os.path.join(path, "report.json") if os.path.isdir(path) else path
    try:
        with open(f) as fh:
            r = json.load(fh)
    except (OSError, ValueError) as e:
        sys.exit(f"compare_runs: {f}: not a readable run report ({e})")
    return r


def phases(path):
    """A line per phase: restored NCC / RMSE, ceiling NCC and restored - ceiling, COM, volume."""
    out = []
    for p in load(path).get("quality", {}).get("phases", []):
        x, c = p["restored"], p.get("ceiling", {})
        d = f"{x['ncc'] - c['ncc']:+.4f}" if "ncc" in c else "n/a"
        out.append(f"  phase {p['bin']}: NCC {x['ncc']:.4f} RMSE {x['rmse_hu']:.1f} HU; ceiling {c.get('ncc', float('nan')):.4f} "
                   f"(restored - ceiling {d}); tumour COM {x.get('tumour_com_mm', float('nan')):.2f} mm, volume "
                   f"{x.get('tumour_volume_pct', float('nan')):+.1f}%"
                   + (f" (ceiling {c['tumour_com_mm']:.2f} mm, {c['tumour_volume_pct']:+.1f}%)" if "tumour_volume_pct" in c else ""))
    return "\n".join(out)


def summary(path):
    r = load(path)
    q = r.get("quality", {}).get("phases", [])
    if not q:
        return f"{path}: wall {r['wall_seconds']:.1f} s (no truth: no quality figures)"
    rest = [p["restored"] for p in q]
    n = len(rest)
    ncc = [x["ncc"] for x in rest]
    hu = [x["rmse_hu"] for x in rest]
    com = [x.get("tumour_com_mm", float("nan")) for x in rest]
    vol = [x.get("tumour_volume_pct", float("nan")) for x in rest]
    fe = [p.get("field_error_mm", {}).get("mean", float("nan")) for p in q]
    rs = sum(p["restore"]["seconds"] for p in r["phases"])
    return (f"{path}: wall {r['wall_seconds']:.1f} s, restores {rs:.1f} s; restored NCC {min(ncc):.4f}-{max(ncc):.4f} "
            f"(mean {sum(ncc) / n:.4f}), RMSE mean {sum(hu) / n:.1f} HU; tumour COM <= 0.5 mm on {sum(c <= 0.5 for c in com)} "
            f"of {n} (max {max(com):.2f}); volume {min(vol):+.1f}..{max(vol):+.1f}% (mean |.| {sum(abs(v) for v in vol) / n:.1f}, "
            f"within 5% on {sum(abs(v) <= 5 for v in vol)}); field error mean {sum(fe) / n:.2f} mm")


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if a != "--phases"]
    if not args:
        sys.exit(__doc__)
    for a in args:
        try:
            print(summary(a))
            if "--phases" in sys.argv[1:]:
                print(phases(a))
        except KeyError as e:
            sys.exit(f"compare_runs: {a}: the report has no field {e} (not a `ct4d run` report.json?)")
