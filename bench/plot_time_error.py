#!/usr/bin/env python3
"""The restore's time against its error, as a picture (SVG, no plotting library needed).

Reads the time-against-error table that `bench_restore ... sweep` prints (a markdown table
whose header starts "| variant | s | iterations | stop | NCC | RMSE HU |"), from its log
or from a markdown file that holds it (the first such table after the first line that
contains --after), and draws two panels: RMSE (HU) and NCC against the restore's seconds,
one numbered point a variant (the key below names them), coloured by what the variant
changes (levels and control spacing, iterations, views per phase, the active control
points, the prior); time on a logarithmic axis, since one variant may cost many times the
rest.

  plot_time_error.py TABLE.md OUT.svg [--after TEXT] [--title TEXT]
"""
import html
import sys


def parse(path, after=None):
    lines = open(path, encoding="utf-8").read().splitlines()
    if after is not None:
        start = next((i for i, l in enumerate(lines) if after in l), None)
        if start is None:
            raise SystemExit(f"plot_time_error: {path}: no line contains {after!r}")
        lines = lines[start:]
    rows, inside = [], False
    for l in lines:
        if l.startswith("| variant | s | iterations | stop | NCC | RMSE HU |"):
            inside = True
            continue
        if inside:
            if l.startswith("|---"):
                continue
            if not l.startswith("|"):
                break
            cells = [c.strip().strip("*").strip() for c in l.strip().strip("|").split("|")]
            try:
                rows.append({"variant": cells[0], "s": float(cells[1]), "iterations": int(cells[2]), "stop": cells[3],
                             "ncc": float(cells[4]), "rmse": float(cells[5])})
            except (ValueError, IndexError):
                raise SystemExit(f"plot_time_error: {path}: a row that is not a variant's figures: {l!r}")
    if not rows:
        raise SystemExit(f"plot_time_error: {path}: no time-against-error table"
                         + (f" after {after!r}" if after is not None else ""))
    return rows


GROUPS = [  # (what the variant changes, colour): the first whose word is in the name
    ("default", "#000000"), ("iterations", "#ff7f0e"), ("views", "#2ca02c"), ("active", "#9467bd"),
    ("prior", "#d62728"), ("level", "#1f77b4")]


def group(name):
    for g, colour in GROUPS:
        if g in name:
            return g, colour
    return "other", "#7f7f7f"


def log_ticks(lo, hi):
    out, d = [], 10.0 ** __import__("math").floor(__import__("math").log10(lo))
    while d <= hi * 1.0001:
        for m in (1, 2, 5):
            if lo <= m * d <= hi:
                out.append(m * d)
        d *= 10
    return out


def nice_ticks(lo, hi, n=5):
    span = hi - lo
    step = 10 ** int(f"{span / n:e}".split("e")[1])
    for m in (1, 2, 5, 10):
        if span / (step * m) <= n:
            step *= m
            break
    t = (lo // step) * step
    out = []
    while t <= hi + 1e-12:
        if t >= lo - 1e-12:
            out.append(round(t, 10))
        t += step
    return out


def panel(rows, key, label, x0, y0, w, h, lower_is_better):
    import math
    s = []
    times = [r["s"] for r in rows]
    xlo, xhi = min(times) / 1.3, max(times) * 1.3
    vals = [r[key] for r in rows]
    pad = 0.08 * (max(vals) - min(vals) or 1.0)
    ylo, yhi = min(vals) - pad, max(vals) + pad

    def X(v):
        return x0 + w * (math.log(v) - math.log(xlo)) / (math.log(xhi) - math.log(xlo))

    def Y(v):
        return y0 + h - h * (v - ylo) / (yhi - ylo)

    s.append(f'<rect x="{x0}" y="{y0}" width="{w}" height="{h}" fill="none" stroke="#444"/>')
    for t in log_ticks(xlo, xhi):
        s.append(f'<line x1="{X(t):.1f}" y1="{y0}" x2="{X(t):.1f}" y2="{y0 + h + 4}" stroke="#ddd"/>')
        s.append(f'<text x="{X(t):.1f}" y="{y0 + h + 16}" text-anchor="middle">{t:g}</text>')
    for t in nice_ticks(ylo, yhi):
        s.append(f'<line x1="{x0 - 4}" y1="{Y(t):.1f}" x2="{x0 + w}" y2="{Y(t):.1f}" stroke="#ddd"/>')
        s.append(f'<text x="{x0 - 6}" y="{Y(t) + 4:.1f}" text-anchor="end">{t:g}</text>')
    s.append(f'<text x="{x0 + w / 2}" y="{y0 + h + 34}" text-anchor="middle">restore time (s, logarithmic)</text>')
    s.append(f'<text x="{x0 - 52}" y="{y0 + h / 2}" text-anchor="middle" transform="rotate(-90 {x0 - 52} {y0 + h / 2})">'
             f'{html.escape(label)} ({"lower" if lower_is_better else "higher"} is better)</text>')
    for n, r in enumerate(rows, 1):
        _, colour = group(r["variant"])
        big = r["variant"].startswith("default")
        s.append(f'<circle cx="{X(r["s"]):.1f}" cy="{Y(r[key]):.1f}" r="{6 if big else 4}" fill="{colour}"/>')
        s.append(f'<text x="{X(r["s"]) + 6:.1f}" y="{Y(r[key]) - 4:.1f}" font-size="10" fill="{colour}">{n}</text>')
    return s


def main(argv):
    args = [a for a in argv[1:]]
    after = title = None
    if "--after" in args:
        i = args.index("--after")
        after = args[i + 1]
        del args[i:i + 2]
    if "--title" in args:
        i = args.index("--title")
        title = args[i + 1]
        del args[i:i + 2]
    if len(args) != 2:
        raise SystemExit(__doc__.strip().splitlines()[-1].strip())
    rows = parse(args[0], after)
    half = (len(rows) + 1) // 2
    W, H = 1100, 475 + 18 * half
    s = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{H}" font-family="DejaVu Sans, sans-serif" '
         f'font-size="12"><rect width="{W}" height="{H}" fill="white"/>']
    s.append(f'<text x="{W / 2}" y="22" text-anchor="middle" font-size="14">'
             f'{html.escape(title or "the restore: time against error, one setting changed at a time")}</text>')
    s += panel(rows, "rmse", "RMSE inside the body, HU", 90, 50, 420, 340, True)
    s += panel(rows, "ncc", "NCC inside the body", 630, 50, 420, 340, False)
    for n, r in enumerate(rows, 1):  # the key: number, variant, its figures
        g, colour = group(r["variant"])
        x, y = (90 if n <= half else 630), 452 + 18 * ((n - 1) % half)
        s.append(f'<circle cx="{x}" cy="{y - 4}" r="4" fill="{colour}"/><text x="{x + 9}" y="{y}" fill="{colour}">'
                 f'{n}: {html.escape(r["variant"])} ({r["s"]:g} s, {r["rmse"]:g} HU, NCC {r["ncc"]:g})</text>')
    s.append("</svg>")
    out = args[1]
    tmp = out + ".tmp"
    with open(tmp, "w", encoding="utf-8") as f:
        f.write("\n".join(s) + "\n")
    import os
    os.replace(tmp, out)
    print(f"plot_time_error: {len(rows)} variants -> {out}")


if __name__ == "__main__":
    main(sys.argv)
