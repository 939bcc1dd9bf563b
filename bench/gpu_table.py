#!/usr/bin/env python3
"""The GPU's current table in bench/RESULTS.md, generated from the logs of one GPU call.

The GPU machine has no ct4d command (none of the Debian libraries the pipeline links), so
`ct4d bench` cannot run there; the core-only benchmarks can. bench/run_gpu_restore.sh
leaves their logs in $OUT (summary.txt with the card, the commit and the date;
bench_recon.log, bench_restore.log, bench_phases.log; astra.log where
bench/run_gpu_peers.sh ran in the same call or another folder is given). This reads them
back and writes the table, the clinical path first, each figure beside its physical
limit where the benchmark states one; --results replaces the `gpu` block of RESULTS.md
(the old block moves to the generated history).
  gpu_table.py LOGDIR [--peers LOGDIR2] [--results bench/RESULTS.md]
"""
import argparse
import os
import re
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from ct4d_bench import update_results  # noqa: E402


def read(folder, name):
    p = os.path.join(folder, name)
    return open(p, errors="replace").read() if os.path.exists(p) else ""


def first(pattern, text, group=1, default=None):
    m = re.search(pattern, text, re.M)
    return m.group(group) if m else default


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("logs")
    ap.add_argument("--peers", help="the folder of a bench/run_gpu_peers.sh call (astra.log), if not LOGDIR")
    ap.add_argument("--results")
    a = ap.parse_args()
    summ, recon = read(a.logs, "summary.txt"), read(a.logs, "bench_recon.log")
    rest, phases = read(a.logs, "bench_restore.log"), read(a.logs, "bench_phases.log")
    astra = read(a.peers or a.logs, "astra.log")
    if not summ or not (recon or rest):
        sys.exit(f"gpu_table: {a.logs}: no summary.txt or no benchmark log")
    lines = summ.splitlines()
    card = lines[1].split(",")[0].strip() if len(lines) > 1 else "unknown card"
    commit = first(r"^commit (\w+)", summ, default="unknown")
    date = first(r"^(\w{3} \w{3} +\d+ .*UTC \d{4})", summ, default="unknown date")
    limit = first(r"texel-rate limit (\d+) G/s", recon, default="?")
    rows = []

    def row(path, what, value, rate=""):
        rows.append(f"| {path} | {what} | {value} | {rate} |")

    m = re.search(r"CLINICAL PATH: FDK of a sorted phase bin, 512\^3 x (\d+) views.*?backprojection ([\d.]+) ms = (\d+) GUPS "
                  r"\((\d+)% of texel rate\), total ([\d.]+) ms", recon)
    if m:
        row("**clinical** (irregular angles, a sorted phase bin: the plain kernel)",
            f"FDK of one phase bin, {m.group(1)} views into 512^3, device resident", f"{m.group(5)} ms",
            f"backprojection {m.group(2)} ms = {m.group(3)} GUPS, {m.group(4)}% of the texel limit ({limit} G/s)")
    h = first(r"host to host through fdk\(\): ([\d.]+) ms median", recon)
    if h:
        row("**clinical**", "the same bin host to host through `fdk()`", f"{h} ms")
    m = re.search(r"^FDK 512\^3 x 680 views 512x384 \(device resident\): .*?backprojection ([\d.]+) ms = (\d+) GUPS \((\d+)% of texel "
                  r"rate\), total ([\d.]+) ms", recon, re.M)
    if m:
        row("**clinical**", "FDK 680 views into 512^3 (plain kernel), device resident", f"{m.group(4)} ms",
            f"backprojection {m.group(1)} ms = {m.group(2)} GUPS, {m.group(3)}% of the texel limit")
    h = first(r"^FDK 512\^3 x 680 host to host through fdk\(\), plain kernel: ([\d.]+) ms median", recon)
    if h:
        row("**clinical**", "FDK 680 views host to host through `fdk()`", f"{h} ms")
    m = re.search(r"forward 68 views 512x384 through 256\^3 \(exact trilinear\): ([\d.]+) ms, .*?(\d+) G samples/s", recon)
    if m:
        row("**clinical** (the restore's pair)", "exact forward, 68 views of 512 x 384 through 256^3", f"{m.group(1)} ms",
            f"{m.group(2)} G samples/s")
    m = re.search(r"back projection \(exact adjoint of the exact forward, atomic adds\), same case: ([\d.]+) ms, (\d+) G samples/s", recon)
    if m:
        row("**clinical** (the restore's pair)", "exact adjoint, the same case", f"{m.group(1)} ms", f"{m.group(2)} G samples/s")
    for grid, block in re.findall(r"restore benchmark on [^:]+: grid (\S+) at .*?\n(.*?)(?=restore benchmark on|\Z)", rest, re.S):
        it = re.search(r"one NLCG iteration \(gradient \+ line search of 1 / 2 trials\): ([\d.]+) / ([\d.]+) ms", block)
        if it:
            v = [it.group(1) + " ms", it.group(2) + " ms"]
            bw = first(r"= +\d+% of (\d+) GB/s", block, default="?")
            fw = first(r"forward projection \(exact\) \+ residual +([\d.]+) ms", block)
            ad = first(r"adjoint \(exact back projection\) +([\d.]+) ms", block)
            row("**clinical** (restore, 70 irregular views of 512 x 384)", f"one NLCG iteration at {grid} (gradient + 1 / 2 trials)",
                f"{v[0]} / {v[1]}", f"exact forward + residual {fw} ms, adjoint {ad} ms (bandwidth {bw} GB/s: the projector pair "
                "is bound by its samples, not by bytes)")
        wr = re.search(r"^restore: ([\d.]+) s \((\d+) iterations.*?\n.*?restored NCC ([\d.]+) RMSE ([\d.]+) HU", block, re.M)
        if wr:
            row("**clinical** (restore)", f"whole restore of one phase at {grid}, default levels", f"{wr.group(1)} s",
                f"{wr.group(2)} iterations; NCC {wr.group(3)}, {wr.group(4)} HU inside the body")
    m = re.search(r"compute of the run: prior FDK ([\d.]+) s \+ phase FDKs ([\d.]+) s \+ restores ([\d.]+) s = ([\d.]+) s", phases)
    if m:
        g = first(r"grid (\S+) at", phases, default="?")
        nccs = [float(x) for x in re.findall(r"\| [\d.]+ \| ([\d.]+) \|$", phases, re.M)]
        rng = f"restored NCC {min(nccs):.3f}-{max(nccs):.3f}" if nccs else ""
        row("**clinical** (10 phases)", f"compute of a 10-phase run of 680 views at {g} (`bench_phases`)", f"{m.group(4)} s",
            f"prior FDK {m.group(1)} s + phase FDKs {m.group(2)} s + restores {m.group(3)} s; {rng}")
    for kind, ms, gups in re.findall(r"^  (packed|quad) views .*?backprojection ([\d.]+) ms = (\d+) GUPS", recon, re.M)[:2]:
        row("footnote: exactly equally spaced full turns only", f"backprojection 512^3 x 680, {kind} views", f"{ms} ms", f"{gups} GUPS")
    peer_card = first(r"GPU: GPU #0: ([^,]+)", astra, default="?")
    # ct4d's host-to-host figures of the peers' own call (run_gpu_peers.sh runs bench_recon_gpu beside ASTRA).
    precon = read(a.peers or a.logs, "bench_recon.log")
    ours = {"clinical: a sorted phase bin (irregular)": first(r"host to host through fdk\(\): ([\d.]+) ms median", precon),
            "full turn": first(r"^FDK 512\^3 x 680 host to host through fdk\(\), plain kernel: ([\d.]+) ms median", precon)}
    for case, views, ms in re.findall(r"^\| (clinical: a sorted phase bin \(irregular\)|full turn) \| (\d+) \| ([\d.]+) ", astra, re.M):
        o = ours.get(case)
        beside = f"ct4d in the same call: {o} ms, {float(ms) / float(o):.0f}x faster" if o else ""
        row(f"peer: ASTRA `FDK_CUDA` ({peer_card}" + (")" if a.peers is None else ", its own call)"),
            f"{case}, {views} views into 512^3, host to host", f"{ms} ms", beside)
    if not astra:
        row("peer: ASTRA `FDK_CUDA`", "not in this call's logs", "", "bench/run_gpu_peers.sh runs it")
    row("peer: RTK's CUDA FDK", "not run", "", "its wheel (itk-rtk-cuda124) needs ITK 5.4's wheels, far past the 64 MiB a GPU "
        "call may carry, and the GPU machine cannot download")
    head = [f"### `ct4d bench` GPU table: {date}, commit {commit}, {card} (generated by `bench/gpu_table.py` from the logs of "
            "`bench/run_gpu_restore.sh`)", "",
            "| path | what | time | against the limit |", "|---|---|---|---|"]
    block = "\n".join(head + rows) + "\n\n"
    print(block)
    if a.results:
        update_results(a.results, "gpu", block)


if __name__ == "__main__":
    main()
