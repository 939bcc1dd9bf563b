"""`ct4d watch` end to end: five acquisitions of the tiny phantom dropped into an inbox,
two of them corrupt (a truncated projection; an RPM trace that ends before the scan
does). Fast settings (3 bins, 2 iterations of the
restore and of its image step).

watch_test.py CT4D [files]: two services watch the inbox; the three good ones are each
  processed once (their DICOM series in OUT/ACQ/dicom), the two bad ones quarantined with
  their reasons beside them, the services still running, and each answers SIGTERM within
  10 s. Then a service stopped during a run resumes it after a restart, completion by
  quiescence and the expected view count, inotify (a marker written into a folder of the
  inbox is seen within seconds by a service that polls every 60 s), and a second service
  of the same name refused (its name lock).
watch_test.py CT4D orthanc: the same five through one service that sends every phase by
  C-STORE (run.send_to) to an Orthanc on loopback: Orthanc's REST API lists each of the
  three good acquisitions' series with all its instances and nothing else; the two bad
  ones quarantined; the service still running and answering SIGTERM within 10 s. Skips
  (77) where Orthanc is not installed, unless CI=true."""
import glob
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "common"))
from peers import Orthanc, need  # noqa: E402

CT4D = sys.argv[1]
MODE = sys.argv[2] if len(sys.argv) > 2 else "files"
failures = []
FAST = ["--set", "restore.max_iterations=2", "--set", "restore.refine_iterations=2", "--set", "sorting.bins=3"]


def check(cond, what):
    print(("ok   " if cond else "FAIL ") + what)
    if not cond:
        failures.append(what)


def journal(out):
    p = os.path.join(out, "journal.jsonl")
    return [json.loads(l) for l in open(p)] if os.path.exists(p) else []


def wait_for(cond, timeout):
    end = time.time() + timeout
    while time.time() < end:
        if cond():
            return True
        time.sleep(0.3)
    return False


def stop(p, what):
    t = time.time()
    p.send_signal(signal.SIGTERM)
    try:
        p.wait(timeout=10)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()
    dt = time.time() - t
    check(dt < 10 and p.returncode == 0, f"{what} answered SIGTERM in {dt:.1f} s (exit {p.returncode})")


if MODE == "orthanc":
    need("Orthanc")
elif MODE != "files":
    raise SystemExit(f"unknown mode {MODE}")

with tempfile.TemporaryDirectory() as tmp:
    src = os.path.join(tmp, "src")
    subprocess.run([CT4D, "phantom", "--preset", "tiny", "--out", src], check=True, capture_output=True)
    inbox, out = os.path.join(tmp, "inbox"), os.path.join(tmp, "out")
    os.makedirs(inbox)
    staging = os.path.join(tmp, "staging")
    os.makedirs(staging)
    names = ["acq_a", "acq_b", "acq_c", "bad_truncated", "bad_trace"]
    for n in names:
        shutil.copytree(src, os.path.join(staging, n))
    hnd = sorted(glob.glob(os.path.join(staging, "bad_truncated", "**", "*.hnd"), recursive=True))[40]
    with open(hnd, "r+b") as f:
        f.truncate(5000)
    vxp = glob.glob(os.path.join(staging, "bad_trace", "**", "*.vxp"), recursive=True)[0]
    lines = open(vxp).read().splitlines()
    data = lines.index("[Data]") + 1
    open(vxp, "w").write("\n".join(lines[:data + 900]) + "\n")  # 30 s of 90: ends during the scan

    pacs = Orthanc(os.path.join(tmp, "orthanc")) if MODE == "orthanc" else None
    send = ["--set", "send.nodes=" + pacs.node("pacs"), "--set", "run.send_to=pacs", "--set", "send.calling_aet=CT4D",
            "--set", "send.connect_timeout_s=5"] if pacs else []
    svc = [subprocess.Popen([CT4D, *FAST, *send, "--log-json", "watch", inbox, "--out", out, "--name", f"svc{i}",
                             "--poll-s", "0.5"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
           for i in ((1,) if pacs else (1, 2))]
    # Dropped in whole (a rename), each marked complete by its marker file.
    for n in names:
        open(os.path.join(staging, n, "READY"), "w").close()
        os.rename(os.path.join(staging, n), os.path.join(inbox, n))
    t0 = time.time()
    finished = lambda: len([e for e in journal(out) if e["event"] in ("done", "quarantined")]) >= 5
    check(wait_for(finished, 240), f"five acquisitions processed in {time.time() - t0:.0f} s")
    j = journal(out)
    done = sorted(e["acquisition"] for e in j if e["event"] == "done")
    quar = sorted(e["acquisition"] for e in j if e["event"] == "quarantined")
    check(done == ["acq_a", "acq_b", "acq_c"], f"the three good ones done, once each: {done}")
    check(quar == ["bad_trace", "bad_truncated"], f"the two bad ones quarantined: {quar}")
    starts = sorted(e["acquisition"] for e in j if e["event"] == "start")
    check(starts == sorted(names), f"each claimed by one service only: {starts}")
    for n in done:
        series = sorted(os.listdir(os.path.join(out, n, "dicom")))
        check(series == ["phase_00", "phase_01", "phase_02"], f"{n}: its DICOM series {series}")
        check(os.path.isdir(os.path.join(inbox, ".ct4d", "done", n)), f"{n}: moved to done/")
    q = os.path.join(inbox, ".ct4d", "quarantine")
    r1 = open(os.path.join(q, "bad_truncated.reason.txt")).read() if os.path.exists(os.path.join(q, "bad_truncated.reason.txt")) else ""
    r2 = open(os.path.join(q, "bad_trace.reason.txt")).read() if os.path.exists(os.path.join(q, "bad_trace.reason.txt")) else ""
    print("     " + r1.replace("\n", "\n     ").rstrip())
    print("     " + r2.replace("\n", "\n     ").rstrip())
    check("exited 3" in r1 and ".hnd" in r1 and "does not fit" in r1, "bad_truncated: the reason names the file and the fault")
    check("exited 3" in r2 and "outside the trace" in r2, "bad_trace: the reason says the trace does not cover the scan")
    check(os.path.isdir(os.path.join(q, "bad_truncated")) and os.path.isdir(os.path.join(q, "bad_trace")),
          "the bad acquisitions lie in quarantine/")
    if pacs:
        # What Orthanc received, by series: each good acquisition's CT series and
        # registrations (its export.json files), every instance of each, nothing more.
        try:
            got = pacs.series_counts()
        finally:
            pacs.stop()
        want_all = {}
        for n in done:
            want = {}
            for k in range(3):
                ex = json.load(open(os.path.join(out, n, "work", "export", f"phase_{k:02d}", "export.json")))
                want.update({s["series_instance_uid"]: s["images"] for s in ex["series"]})
                want.update({r["series_instance_uid"]: 1 for r in ex["registrations"]})
            have = {uid: got.get(uid, 0) for uid in want}
            check(have == want and len(want) == 6,
                  f"{n}: Orthanc holds its {len(want)} series with {sum(want.values())} instances: {sorted(have.values())}")
            st = subprocess.run([CT4D, "send-status", os.path.join(out, n, "outbox"), "--json"], capture_output=True, text=True)
            check(st.returncode == 0 and not json.loads(st.stdout)["pending"], f"{n}: nothing left in its outbox")
            want_all.update(want)
        check(set(got) == set(want_all), f"Orthanc holds nothing else: {len(got)} series, {len(want_all)} sent")
        check(all(not os.path.exists(os.path.join(out, n, "outbox")) for n in quar), "the bad ones sent nothing")
    check(all(p.poll() is None for p in svc), "the services still running after the bad acquisitions")
    for i, p in enumerate(svc):
        stop(p, f"service {i + 1}")
    if pacs:
        print(f"{len(failures)} failed" if failures else "all checks passed")
        sys.exit(1 if failures else 0)

    # SIGTERM during a run: the acquisition stays claimed; the restart resumes it.
    shutil.copytree(src, os.path.join(staging, "acq_d"))
    open(os.path.join(staging, "acq_d", "READY"), "w").close()
    os.rename(os.path.join(staging, "acq_d"), os.path.join(inbox, "acq_d"))
    p = subprocess.Popen([CT4D, *FAST, "watch", inbox, "--out", out, "--name", "svc1", "--poll-s", "0.5"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    rec = os.path.join(out, "acq_d", "work", "records", "restore_00.json")
    check(wait_for(lambda: os.path.exists(rec), 120), "acq_d: its first phase restored")
    stop(p, "the service in the middle of acq_d")
    check(os.path.isdir(os.path.join(inbox, ".ct4d", "claimed", "svc1", "acq_d")), "acq_d stays claimed by svc1")
    r = subprocess.run([CT4D, *FAST, "watch", inbox, "--out", out, "--name", "svc1", "--once"], capture_output=True, text=True)
    check(r.returncode == 0, "the restarted service (--once) exits 0")
    log = open(os.path.join(out, "logs", "acq_d.log")).read()
    check("restore_00: up to date" in log and log.count("restore_00: no record, running") == 1,
          "the restart resumed acq_d: its restored phase 0 reused, not redone")
    j = journal(out)
    check(any(e["event"] == "interrupted" and e["acquisition"] == "acq_d" for e in j) and
          any(e["event"] == "done" and e["acquisition"] == "acq_d" for e in j), "journal: acq_d interrupted, then done")
    check(sorted(os.listdir(os.path.join(out, "acq_d", "dicom"))) == ["phase_00", "phase_01", "phase_02"],
          "acq_d: its DICOM series")

    # Complete by quiescence and the expected projection count (no marker): too few
    # expected views leave it in the inbox; the right count takes it.
    shutil.copytree(src, os.path.join(staging, "acq_e"))
    os.rename(os.path.join(staging, "acq_e"), os.path.join(inbox, "acq_e"))
    time.sleep(1.5)
    quiet = ["--marker", "", "--quiet-s", "1", "--once"]
    r = subprocess.run([CT4D, *FAST, "watch", inbox, "--out", out, "--name", "svc3", "--expect-views", "121", *quiet],
                       capture_output=True, text=True)
    check(r.returncode == 0 and os.path.isdir(os.path.join(inbox, "acq_e")), "121 views expected, 120 there: not taken")
    r = subprocess.run([CT4D, *FAST, "watch", inbox, "--out", out, "--name", "svc3", "--expect-views", "120", *quiet],
                       capture_output=True, text=True)
    check(r.returncode == 0 and os.path.isdir(os.path.join(inbox, ".ct4d", "done", "acq_e")) and
          any(e["event"] == "done" and e["acquisition"] == "acq_e" for e in journal(out)),
          "120 views expected and quiet: taken and done")

    # inotify: a service that polls every 60 s sees a marker written into a folder of
    # the inbox at once; a second service of its name is refused.
    err = os.path.join(tmp, "svc4.log")
    p = subprocess.Popen([CT4D, *FAST, "watch", inbox, "--out", out, "--name", "svc4", "--poll-s", "60"],
                         stdout=subprocess.DEVNULL, stderr=open(err, "w"))
    check(wait_for(lambda: "inotify on " in open(err).read(), 20), "the service watches the inbox by inotify")
    shutil.copytree(src, os.path.join(inbox, "acq_f"))
    time.sleep(1.0)
    t0 = time.time()
    open(os.path.join(inbox, "acq_f", "READY"), "w").close()
    started = lambda: any(e["event"] == "start" and e["acquisition"] == "acq_f" for e in journal(out))
    check(wait_for(started, 10), f"acq_f's marker seen in {time.time() - t0:.1f} s (polling every 60 s)")
    r = subprocess.run([CT4D, "watch", inbox, "--out", out, "--name", "svc4", "--once"], capture_output=True, text=True)
    check(r.returncode == 2 and "svc4.lock" in r.stderr, f"a second svc4 refused (exit {r.returncode}): {r.stderr.strip()[-160:]}")
    stop(p, "the service in the middle of acq_f")

print(f"{len(failures)} failed" if failures else "all checks passed")
sys.exit(1 if failures else 0)
