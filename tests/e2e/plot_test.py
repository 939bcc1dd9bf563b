"""bench/plot_time_error.py as a user runs it: a sweep table becomes an SVG with one
numbered point a variant in each panel and a key naming them all; a file without the
table, or with a row that is not figures, is refused non-zero, naming the file or the
row; --after picks the table that follows a heading. Usage: plot_test.py SOURCE_DIR."""
import os
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET

SRC = sys.argv[1]
SCRIPT = os.path.join(SRC, "bench", "plot_time_error.py")
failures = []


def check(cond, what):
    print(("ok   " if cond else "FAIL ") + what)
    if not cond:
        failures.append(what)


HEAD = "| variant | s | iterations | stop | NCC | RMSE HU | active / all coefficients (finest) |\n|---|---|---|---|---|---|---|\n"
ROWS = ("| **default: levels 60, 30, 15 mm, 40 iterations a level** | **0.93** | 102 | cost change | **0.9473** | **74.5** | 20400 / 20400 |\n"
        "| levels 60, 30 mm | 0.62 | 75 | cost change | 0.9465 | 74.8 | 4320 / 4320 |\n"
        "| 9 views (one in 8 of the bin) | 0.59 | 92 | cost change | 0.9267 | 87.0 | 20400 / 20400 |\n")


def run(*args):
    return subprocess.run([sys.executable, SCRIPT, *args], capture_output=True, text=True)


with tempfile.TemporaryDirectory() as d:
    md = os.path.join(d, "sweep.md")
    # Two tables: --after chooses the second (three variants), without it the first (one).
    open(md, "w").write("# first\n\n" + HEAD + ROWS.splitlines()[1] + "\n\ntext\n\n## the one\n\n" + HEAD + ROWS + "\nafter\n")
    svg = os.path.join(d, "out.svg")
    r = run(md, svg, "--after", "## the one", "--title", "a title")
    check(r.returncode == 0 and "3 variants" in r.stdout, f"three variants plotted: {r.stdout.strip()} {r.stderr.strip()}")
    root = ET.parse(svg).getroot()
    ns = "{http://www.w3.org/2000/svg}"
    circles = root.findall(f"{ns}circle")
    texts = ["".join(t.itertext()) for t in root.findall(f"{ns}text")]
    check(len(circles) == 3 * 3, f"a point a variant in each of two panels and in the key: {len(circles)} circles")
    check(any(t.startswith("1: default") for t in texts) and any(t.startswith("3: 9 views") for t in texts),
          "the key numbers and names every variant")
    check("a title" in texts, "the title is drawn")
    check(not os.path.exists(svg + ".tmp"), "no temporary file left")
    r = run(md, svg)
    check(r.returncode == 0 and "1 variants" in r.stdout, f"without --after the first table: {r.stdout.strip()}")

    empty = os.path.join(d, "empty.md")
    open(empty, "w").write("# nothing here\n")
    r = run(empty, os.path.join(d, "x.svg"))
    check(r.returncode != 0 and "empty.md" in r.stderr and "no time-against-error table" in r.stderr,
          f"a file without the table is refused, naming it: {r.stderr.strip()}")
    check(not os.path.exists(os.path.join(d, "x.svg")), "and nothing is written")
    r = run(md, os.path.join(d, "x.svg"), "--after", "no such heading")
    check(r.returncode != 0 and "no such heading" in r.stderr, f"an --after that matches nothing is refused: {r.stderr.strip()}")
    bad = os.path.join(d, "bad.md")
    open(bad, "w").write(HEAD + "| levels 60 mm | fast | 75 | cost change | 0.9 | 74.8 | 1 / 1 |\n")
    r = run(bad, os.path.join(d, "x.svg"))
    check(r.returncode != 0 and "levels 60 mm | fast" in r.stderr, f"a row that is not figures is refused, naming it: {r.stderr.strip()}")

print(f"{len(failures)} failures")
sys.exit(1 if failures else 0)
