#!/usr/bin/env python3
"""One line per `ct4d run` report (report.json, or a run folder holding one): the wall, the
restores' time, and the restored phases against the truth (NCC, RMSE, tumour centre of
mass and volume, field error), to compare settings on one acquisition.
  python3 bench/compare_runs.py RUN_OR_REPORT_JSON [...]"""
import json
import os
import sys


def summary(path):
    f = os.path.join(path, "report.json") if os.path.isdir(path) else path
    try:
        with open(f) as fh:
            r = json.load(fh)
    except (OSError, ValueError) as e:
        sys.exit(f"compare_runs: {f}: not a readable run report ({e})")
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
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    for a in sys.argv[1:]:
        try:
            print(summary(a))
        except KeyError as e:
            sys.exit(f"compare_runs: {a}: the report has no field {e} (not a `ct4d run` report.json?)")
